"""Offline tooling for deepavo: the numpy reference of the pose network (golden files)
and, in `train`, the JAX trainer that exports weights in `weights_format/`."""
