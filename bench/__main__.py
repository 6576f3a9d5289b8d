"""``python -m bench``: every benchmark in turn."""

from bench import reach, synthesis

for name, module in (("synthesis", synthesis), ("reach", reach)):
    print(f"\n=== {name} ===")
    module.main([])
