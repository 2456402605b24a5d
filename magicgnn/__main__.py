"""``python -m magicgnn ...`` is the ``magicgnn`` command line (see ``magicgnn.cli``)."""
import sys

from .cli import main

sys.exit(main())
