"""pfslam: particle-filter SLAM for ground vehicles."""

import os

# numba's default order tries TBB first and warns when the installed TBB is too old; OpenMP
# (shipped with numba's wheels) is as fast for our prange kernels. Set before numba is imported.
os.environ.setdefault("NUMBA_THREADING_LAYER_PRIORITY", "omp workqueue tbb")
# OpenMP's idle threads (Open3D's kernels, numba's omp layer) spin for a while after each parallel
# region by default: in the texture pass they then take the cores that the stereo matcher's own
# threads need (the pass's CPU time per frame fell by a quarter with them asleep). Read once, when
# the OpenMP runtime loads: set before anything imports open3d or runs a parallel kernel.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
# numba's `cache=True` writes beside the sources; a read-only install gets a user cache instead
if "NUMBA_CACHE_DIR" not in os.environ and not os.access(os.path.dirname(__file__), os.W_OK):
    os.environ["NUMBA_CACHE_DIR"] = os.path.join(
        os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "pfslam", "numba")



def __getattr__(name: str):
    """``__version__`` is read from the installed metadata when first asked for: importing
    importlib.metadata costs every command's start-up, and only ``--version`` and the run
    records need it."""
    if name == "__version__":
        from importlib.metadata import PackageNotFoundError, version
        try:
            value = version("pfslam")
        except PackageNotFoundError:  # pragma: no cover - running from a source tree
            value = "0.0.0+unknown"
        globals()["__version__"] = value
        return value
    raise AttributeError(f"module 'pfslam' has no attribute {name!r}")


from pfslam.hookspecs import hookimpl  # noqa: E402  (the one public marker for plugin authors)

__all__ = ["__version__", "hookimpl"]
