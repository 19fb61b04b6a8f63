"""Shared pieces of wsn-ugv: models, configuration, costs, wire format, the core contract.

Importing it has no effect; the processes set their BLAS threads through
:func:`common.blas.one_blas_thread`.
"""
