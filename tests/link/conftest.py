import sys
from pathlib import Path

# the tests import their shared helpers (linkhelpers.py) by name; pytest runs with --import-mode=importlib
sys.path.insert(0, str(Path(__file__).resolve().parent))
