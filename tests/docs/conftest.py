"""The docs generators live in tools/docgen (not a package of the project): make them
importable for these tests."""

import sys
from pathlib import Path

DOCGEN = Path(__file__).resolve().parents[2] / "tools" / "docgen"
if str(DOCGEN) not in sys.path:
    sys.path.insert(0, str(DOCGEN))
