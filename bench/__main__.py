"""``python -m bench``: every benchmark in turn."""

from bench import cosim_throughput, end_to_end, reach, synthesis

for name, module in (("synthesis", synthesis), ("reach", reach), ("cosim_throughput", cosim_throughput),
                     ("end_to_end", end_to_end)):
    print(f"\n=== {name} ===")
    module.main([])
