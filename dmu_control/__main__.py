"""``python -m dmu_control`` = ``dmu-control``."""

import sys

from .cli import main

sys.exit(main())
