"""pendulab: software for pendulum control test rigs.

The importable core lives here (the repository's ``shared/`` folder): rig models and
parameter sets, linearisation, control laws, encoders and speed estimation. Services
(``pendulab.services``) and the dashboard (``pendulab.dashboard``) are thin shells
around these pieces.
"""

__version__ = "0.1.0"
