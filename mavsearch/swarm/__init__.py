"""The swarm step both drivers run: the engine and its exchange strategies."""
