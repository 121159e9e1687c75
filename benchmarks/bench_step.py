"""Print the speed of the compiled time loop for several tissue sizes, as a plain-text table.

    python benchmarks/bench_step.py [N ...]

The serial rows of ``vertexflow bench --threads 1 --sizes N,...``: the same timing
(``vertexflow.study.benchmark.bench``), the sizes checked as that command checks them, printed
by ``benchmark.format_table`` (the table of benchmarks/README.md).
"""

import sys

from vertexflow.errors import ConfigError
from vertexflow.study.benchmark import DEFAULT_SIZES, LEAST_SIZE, bench, cell_counts, format_table


def main(argv: list[str]) -> None:
    try:
        sizes = cell_counts("N", ",".join(argv), LEAST_SIZE) or DEFAULT_SIZES
    except ConfigError as err:
        raise SystemExit(str(err)) from None
    print(format_table(bench(tuple(sizes))))


if __name__ == "__main__":
    main(sys.argv[1:])
