"""The application on top of the platform: the `omnilab` command line, the launcher of the
three hosts and the console, headless and virtual runs, analysis of recordings.

It is the only package that may import every other (docs/ARCHITECTURE.md, "Layers").
"""

import omnilab  # noqa: F401  # installs the compiled kernels' guard (omnilab.kernels)
