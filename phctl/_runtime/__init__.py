"""phctl's one internal namespace: what its packages share, and what no one else should rely on.

Devices, meshes and threads (``parallel``), compute precision (``precision``), compiling ahead
(``ahead``), host constants onto the device (``host``), content hashes (``digest``), memory
bounds (``memory``) and the flags' numbers (``numbers``). Every module of phctl may import these
(and tests and benchmarks may too); they are not part of the public API. Any other private module
is its own package's alone (CONTRIBUTING.md, "Privacy"; ``.ci/check_private.py`` checks it).
"""
