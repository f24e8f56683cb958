"""One module per ``tgld`` subcommand (see ``server.cli``)."""
