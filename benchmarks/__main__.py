"""``python -m benchmarks [STUDY] [--json FILE] [--quick] [--repeats N]``: the same as ``workbench bench``."""

from __future__ import annotations

import sys

from workbench.cli.main import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
