"""Where the tests find the repository, its configs, the test data and the real data sets beside it."""
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
CONFIGS = REPO / "configs"
TEST_DATA = REPO / "tests" / "data"
SHARED_DATA = REPO.parent / "shared" / "data"     # the real recordings, where this machine has them
