"""The pipeline's kernels (Numba) and their owners; see docs/architecture.md."""

from doa_daemon._numba_cache import install_call_policy

install_call_policy()
