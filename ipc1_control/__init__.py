"""IPC-1: decision making and closed-loop control."""

import omnilab  # noqa: F401  # installs the compiled kernels' guard (omnilab.kernels)
