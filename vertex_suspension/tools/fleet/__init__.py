"""Fleet scale: the commands' independent tasks on Ray (README "Fleet").

``runner`` (executors, retries, resume, progress), ``jobs`` (replay, blind test, design),
``manifest`` and ``compare`` (diagnose / identify over a fleet manifest, the fleet report),
``cli`` (the ``--workers`` / ``--ray`` / ``--manifest`` flags).
"""
