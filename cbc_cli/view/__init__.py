"""``cbc view``: a live page of one results file (:mod:`.data` reads it, :mod:`.server` serves it)."""
