"""Application layer of elppc-jax: TOML configs (``tuning.config``), runs and reports (``tuning.runs``,
``tuning.report``) and the ``elppc`` command line (``tuning.cli``).

Nothing is imported here on purpose: ``tuning.cli`` must set ``XLA_FLAGS`` before jax is first imported, and
importing this package must not import jax. Import the submodules directly.
"""
