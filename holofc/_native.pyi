# Type stub of the compiled holofc._native (setup.py builds it from holofc/_native.c): its
# functions and types are not described here, so a type checker takes them as Any.
# (issue 25: the C is held to its Python definitions by tests, not by types)
from typing import Any

def __getattr__(name: str) -> Any: ...
