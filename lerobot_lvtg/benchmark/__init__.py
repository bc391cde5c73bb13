"""The paper's evaluation protocol run end to end with the package's commands (`sim_protocol`), shared by
`benchmarks/bench_sim_protocol.py` and `lvtg-demo`."""
