"""``python -m actors.evaluate`` (see :mod:`actors.evaluate`)."""

import sys

from actors.evaluate.protocol import main

sys.exit(main())
