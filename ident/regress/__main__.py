"""``python -m ident.regress``: the command line (:mod:`ident.regress.cli`)."""

import sys

from .cli import main

sys.exit(main())
