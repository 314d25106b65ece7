"""The command line (`shev-dash`): the parser and one handler per subcommand (`commands`)."""
