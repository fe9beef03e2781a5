import sys
from pathlib import Path

# Reuse the runtime tests' small real StagedPolicy (StagedConvNet); spawned workers inherit
# sys.path, so they can import it (and reach_env) too.
_HERE = Path(__file__).parent
for p in (_HERE, _HERE.parent / "runtime"):
    if str(p) not in sys.path:
        sys.path.insert(0, str(p))
