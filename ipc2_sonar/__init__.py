"""IPC-2: fires the eight ultrasonic sensors, filters their echoes, sends scans to IPC-1."""

import omnilab  # noqa: F401  # installs the compiled kernels' guard (omnilab.kernels)
