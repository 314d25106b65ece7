"""`shev-dash bench`: the benchmarks whose figures the docs' figures page reports. Only the
bench command imports this package; the model, the board and the servers never do."""
