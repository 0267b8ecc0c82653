"""Plug-ins: the contracts every plant, estimator and controller meets (:mod:`pmsm.plugins.contracts`) and the
registries that find them by name (:mod:`pmsm.plugins.registry`, light: listing names imports no numba)."""
