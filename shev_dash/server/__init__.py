"""What users and scripts talk to, ControlDesk's part: the REST API (`api`, `api_studies`,
`api_types`), the viser dashboard (`dashboard`, `instruments`), the access policy of both
(`security`) and `serve`, which starts them beside the board. The static pages live in the
top-level `web/`."""
