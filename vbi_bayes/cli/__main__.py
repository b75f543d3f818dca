"""``python -m vbi_bayes.cli``."""

import sys

from vbi_bayes.cli import main

sys.exit(main())
