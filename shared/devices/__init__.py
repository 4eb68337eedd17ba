"""Real rigs behind a serial link: the binary protocol between the host and a
microcontroller I/O board (``protocol``), the link budget computed from its frame sizes
(``budget``), a device emulator that speaks the protocol on a pseudo-terminal with the
emulated rig behind it (``device``), and the acquisition backend that drives a board
over pyserial and fills the same sensor messages as the emulated backends
(``serial_backend``). ``docs/hardware.md`` documents the protocol.

Modules: ``protocol``, ``budget``, ``device``, ``serial_backend``, ``c_core`` (the firmware's
C core through ctypes), ``kernel_workers`` (the kernel threads that hand a port's bytes
to its reader, raised for a real-time acquisition).

May import: :mod:`pendulab.wire` (the sensor message), :mod:`pendulab.control`,
:mod:`pendulab.sensing` (the emulated rig behind the device emulator, the estimators'
encoder resolutions), :mod:`pendulab.plant` (parameter sets), :mod:`pendulab.common`.
"""
