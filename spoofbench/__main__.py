"""``python -m spoofbench``: the ``spoofbench`` command (docs/ARCHITECTURE.md, interface)."""

import sys

from spoofbench.cli import main

if __name__ == "__main__":
    sys.exit(main())
