"""pfslam: particle-filter SLAM for ground vehicles."""

import os
from importlib.metadata import PackageNotFoundError, version

# numba's default order tries TBB first and warns when the installed TBB is too old; OpenMP
# (shipped with numba's wheels) is as fast for our prange kernels. Set before numba is imported.
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")
# numba's `cache=True` writes beside the sources; a read-only install gets a user cache instead
if "NUMBA_CACHE_DIR" not in os.environ and not os.access(os.path.dirname(__file__), os.W_OK):
    os.environ["NUMBA_CACHE_DIR"] = os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "pfslam", "numba")

try:
    __version__ = version("pfslam")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0+unknown"

from pfslam.hookspecs import hookimpl  # noqa: E402  (the one public marker for plugin authors)

__all__ = ["__version__", "hookimpl"]
