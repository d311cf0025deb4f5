"""The serial line between the hosts and the codecs of the world's buses."""

import omnilab  # noqa: F401  # installs the compiled kernels' guard (omnilab.kernels)
