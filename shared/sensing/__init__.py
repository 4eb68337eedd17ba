"""What the rig's sensors give and how the state is recovered from it: encoders and the
potentiometer, speed estimators, the emulated rig (plant plus sensors, the emulator the
acquisition runs), models augmented with effects the nominal ones leave out, and the
state estimators.

Modules: ``encoders``, ``speed``, ``speed_evaluation``, ``emulator``, ``augmented``,
``augmented_emulators``, ``estimation``.

May import: :mod:`pendulab.plant`, :mod:`pendulab.common`.
"""
