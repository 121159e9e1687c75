"""Print the speed of the compiled time loop for several tissue sizes.

    python benchmarks/bench_step.py [N ...]
"""

import sys

from vertexflow.study.benchmark import DEFAULT_SIZES, bench, format_table

if __name__ == "__main__":
    sizes = tuple(int(a) for a in sys.argv[1:]) or DEFAULT_SIZES
    print(format_table(bench(sizes)))
