"""``python -m crowdjax.cli ...`` = ``crowdjax ...``."""

import sys

from crowdjax.cli import main

sys.exit(main())
