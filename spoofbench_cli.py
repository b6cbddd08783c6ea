"""The ``spoofbench`` console script.

It lives outside the package on purpose: importing anything inside ``spoofbench`` first
imports the package itself (gymnasium, numpy, pandas: about half a second), and a Ctrl-C
in that time would otherwise print a traceback, before the CLI's own handler exists.
"""

from __future__ import annotations

import sys


def main() -> int:
    """Run the CLI; a Ctrl-C at any moment, imports included, is one line and exit 130."""
    try:
        from spoofbench.cli import main as cli_main

        return cli_main()
    except KeyboardInterrupt:
        print("spoofbench: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
