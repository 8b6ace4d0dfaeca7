"""Recordings of runs: MCAP files written from the bus (:mod:`.recorder`, the recorder
service's core), read back (:mod:`.mcapfile`), replayed into the estimators
(:mod:`.replay`) and drawn (:mod:`.report`).  Nothing here imports Zenoh."""
