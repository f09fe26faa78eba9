"""``python -m heli_lmi_ros.cli``: the ``heli-lmi`` command."""

import sys

from heli_lmi_ros.cli import main

sys.exit(main())
