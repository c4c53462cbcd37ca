"""Internal plumbing: devices, meshes and threads (``parallel``), and compute precision
(``precision``). Not part of the public API."""
