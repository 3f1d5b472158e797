"""One module per `prb` verb: HELP, add_arguments(parser), main(args) -> int."""
