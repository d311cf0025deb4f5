"""omnilab's base layer: robot description, runtime, geometry, recording, plugins."""

from omnilab import kernels

kernels.install()  # before any compiled module of the 1 ms paths is imported
