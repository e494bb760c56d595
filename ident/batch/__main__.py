"""``python -m ident.batch``: the command line (:mod:`ident.batch.cli`)."""

import sys

from .cli import main

sys.exit(main())
