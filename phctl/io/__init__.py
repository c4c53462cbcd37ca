"""The edges: HDF5 trajectory files, model serialisation, the object store."""
