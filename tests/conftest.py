"""Suite-wide settings."""

import multiprocessing

# A forked worker deadlocks inside OpenCV's thread pool once the parent has run OpenCV code (which the
# suite does all the time); every pool in cellkit names spawn/forkserver, and this keeps a test's own
# plain ProcessPoolExecutor() from forking too.
multiprocessing.set_start_method("spawn", force=True)
