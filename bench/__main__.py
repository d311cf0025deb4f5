"""`python -m bench [--quick] [--json FILE] [--only NAME]` (what `make bench` runs): the same as
`omnilab bench`, every benchmark in one table and one JSON file."""

from __future__ import annotations

import sys

from bench.runall import main

if __name__ == "__main__":
    sys.exit(main())
