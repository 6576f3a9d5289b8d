"""``python -m bench``: every benchmark in turn."""

from bench import campaign, cosim_throughput, cost, end_to_end, memory, reach, synthesis, tolerances

for name, module in (("synthesis", synthesis), ("reach", reach), ("cost", cost), ("tolerances", tolerances),
                     ("cosim_throughput", cosim_throughput),
                     ("end_to_end", end_to_end), ("memory", memory), ("campaign", campaign)):
    print(f"\n=== {name} ===")
    module.main([])
