"""Groups of ``of2`` commands kept out of :mod:`of2.cli`; each module has ``register(app)``."""
