"""``python -m lapp_model.evaluation``: the paper's tables for exported models (see :mod:`.cli`)."""

import sys

from lapp_model.evaluation.cli import main

sys.exit(main())
