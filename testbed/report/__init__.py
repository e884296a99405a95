"""What a run leaves for people: ``results`` (metrics, results.json), ``plots`` (batch
figures), ``render`` (a scenario at a step as a PNG) and ``logreader`` (the node logs)."""
