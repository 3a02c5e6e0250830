"""The calibration of the unpublished mount coordinates: :mod:`.compute` (the fit),
:mod:`.report` (the configuration text written), :mod:`.cli` (``vertex-suspension calibrate``)."""
