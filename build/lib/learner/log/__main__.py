"""``python -m learner.log {info,recover}`` (see :mod:`learner.log.cli`)."""

import sys

from learner.log.cli import main

sys.exit(main())
