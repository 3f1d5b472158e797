"""The `prb` command line tool: api (pure functions the verbs share) and verbs (one each)."""
