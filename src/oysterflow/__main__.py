import sys

from oysterflow.cli import entry_point

sys.exit(entry_point())
