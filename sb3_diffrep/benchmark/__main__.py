"""``python -m sb3_diffrep.benchmark``: see :mod:`sb3_diffrep.benchmark.cli`."""

from sb3_diffrep.benchmark.cli import main

if __name__ == "__main__":
    main()
