"""Chapter 2.3.5 component search: :mod:`.compute` (the search and its verification),
:mod:`.report` (files and figure), :mod:`.cli` (``vertex-suspension design``)."""
