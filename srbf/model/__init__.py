"""The first level: per-pixel models of a light stack.

Data flows through it top-down: :mod:`.sphere` (light directions, frames, Hammersley and
grid sets), :mod:`.bases` (SRBF, SH, PTM, HSH, PCA: functions of the light direction),
:mod:`.quadrature` (weights of the sampled lights), :mod:`.projection` (the stack
projected on a basis, streamed from EXR), :mod:`.constraint` (eqs. 9–21: the
constrained least squares), :mod:`.fitting` (``fit``: the maps and their
:class:`~.fitting.FitResult`), :mod:`.neural` (the NeuralRTI-style decoder, trained to a
``FitResult`` too).  Each basis's relighting kernel is in :mod:`srbf.relight`.
"""
