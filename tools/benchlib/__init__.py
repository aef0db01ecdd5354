"""The pieces of ``tools/bench.py``: timing the real filter (:mod:`.filterbench`), a whole run in
a process of its own (:mod:`.endtoend`), the course-style speed reference (:mod:`.reference`) and
the mapper's memory on a long synthetic drive plus start-up times (:mod:`.city`)."""
