"""``python -m vbi_bayes.cli``."""

import sys

from . import main

sys.exit(main())
