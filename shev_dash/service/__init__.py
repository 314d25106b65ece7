"""The application service: the rig's use cases (runs, pedals, tuning, parameter sets, batch
jobs and studies, recordings), called alike by the API, the dashboard and every other front
end, as Jupyter Server's handlers call its managers."""
