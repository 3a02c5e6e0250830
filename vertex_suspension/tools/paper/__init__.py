"""Reproduction of the dissertation's quantitative results: :mod:`.compute` (one row per result),
:mod:`.crossval` (leave-one-group-out calibration), :mod:`.report` (files and figures), :mod:`.cli`
(``vertex-suspension paper``)."""
