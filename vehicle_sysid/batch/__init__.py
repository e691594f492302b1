"""Fleet scale: the same fit (and diagnosis) of many logs on Dask distributed.

:mod:`.inputs` finds the logs and keys each by content; :mod:`.job` is what a worker
runs for one log (plain functions of the core and the readers, no Dask); :mod:`.store`
keeps one JSON per finished log in the output directory (written atomically, so a killed
batch resumes and loses no finished row) and builds results.csv / results.parquet from
them; :mod:`.runner` drives a Dask client (an embedded LocalCluster or a scheduler's
address) with a bounded number of logs in flight.
"""
