"""``python -m dahl_gym_cli ...`` is ``dahl-gym ...``."""

import sys

from . import main

sys.exit(main())
