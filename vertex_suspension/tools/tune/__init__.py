"""Chapter 4.1.4 settings optimiser: :mod:`.compute` (criteria, interlocks, search),
:mod:`.report` (files and figure), :mod:`.cli` (``vertex-suspension tune``)."""
