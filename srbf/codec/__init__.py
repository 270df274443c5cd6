"""The second level and the file: relighting maps ⇄ ``.srbf`` (docs/bitstream.md).

Stages, each behind a narrow contract (only :mod:`.container` writes bytes):

* :mod:`.transform` — the 2-D CDF 9/7 lifting wavelet (:mod:`.lifting`: its compiled steps);
* :mod:`.quantize` — dead-zone scalar quantization;
* :mod:`.models` — the context classes and probability models;
* :mod:`.walk`, :mod:`.rangecoder`, :mod:`.coder` — the compiled coding walk and range
  coder, planes in threads; :mod:`.entropy` — the same walk in numpy over constriction,
  the reference they are tested against;
* :mod:`.ratecontrol` — quantizer steps that meet a target file size;
* :mod:`.frame` — bitstream version 2's orthonormal frame, colour and chroma prediction;
* :mod:`.wavelet` — the ``wavelet-v1`` map codec built from those (versions 1 and 2);
* :mod:`.header`, :mod:`.container` — the JSON header and the chunked file;
* :mod:`.api` — :func:`encode_maps`, :func:`encode`, :func:`decode`.
"""
from .api import Decoded, EncodeResult, decode, encode, encode_maps
from .container import read_header
from .header import header_directions
from .wavelet import YUV_MATRIX, V2Options

__all__ = ["encode", "encode_maps", "decode", "Decoded", "EncodeResult", "read_header", "header_directions", "YUV_MATRIX", "V2Options"]
