"""Files in and out: :mod:`.dataset` (the ``srbf-lightstack`` directory format, read and
written), :mod:`.exr` (OpenEXR images, atomic writes; :mod:`._exrzip` reads srbf's own
ZIP EXRs fast), :mod:`.colour` (sRGB and PNG).  The ``.srbf`` file is :mod:`srbf.codec`'s.
"""
