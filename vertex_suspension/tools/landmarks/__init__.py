"""Model-side landmarks: :mod:`.compute` (the values and the comparison), :mod:`.report` (the
text table), :mod:`.cli` (``vertex-suspension landmarks``)."""
