"""The world: the robot and its room in pymunk, the drive train, the sonar."""

import omnilab  # noqa: F401  # installs the compiled kernels' guard (omnilab.kernels)
