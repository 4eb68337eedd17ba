"""The command line and the launcher: ``pendulab`` and its subcommands, ``pendulab up``
(starting and watching the services), the demo and the identification commands.

Modules: ``cli``, ``deployment`` (which configuration, and a client's settings for it),
``launcher`` (the shell of ``pendulab up``: its processes and Zenoh session),
``supervision`` (its pure core: the restart policy, the per-process state machine, the
status lines), ``device_emulator`` (the emulated I/O board ``pendulab up`` runs),
``demo``, ``identify_cli``.

May import: every layer below it, and the service and dashboard shells (:mod:`pendulab.services`,
:mod:`pendulab.dashboard`).
"""
