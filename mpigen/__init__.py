"""mpigen: motion-planning dataset generation (an open MπNets expert pipeline).

This package is deliberately tiny: the version, the root exception and the command-line shell
(`mpigen.cli`). The pipeline stages live in the top-level packages robot/, scenes/, experts/,
datagen/, schemas/ and training/.
"""

from core import MpigenError, __version__

__all__ = ["MpigenError", "__version__"]
