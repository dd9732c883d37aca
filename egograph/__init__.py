"""egograph: full-body motion from egocentric body-worn sensors by factor-graph optimisation."""

import logging

__version__ = "0.1.0"

logging.getLogger(__name__).addHandler(logging.NullHandler())
