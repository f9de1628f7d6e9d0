"""The `sumo-bridge` command line: one entry point, subcommands."""
