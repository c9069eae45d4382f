# Type stubs for the compiled extension zerotouch._core (checked by mypy.stubtest).
from __future__ import annotations

__version__: str
