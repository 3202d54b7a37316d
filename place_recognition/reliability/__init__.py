"""What a model knows about its own reliability: novelty, `reliable`, the temporal filter and gate."""
