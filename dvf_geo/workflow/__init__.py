"""The workflow around the engine: from two epoch files to a finished run folder.

:mod:`.epochs` opens the inputs, :mod:`.tiling` plans the tile pairs from point counts,
:mod:`.tasks` makes each pair a resumable task that runs :func:`dvf_geo.engine.estimate_tile`,
:mod:`.cluster` runs the tasks (in process or on Dask), :mod:`.merge` streams their results
into the products, :mod:`.records` records versions in ``run.json``, and :mod:`.run` drives
it all (``dvfgeo run``). It imports the engine and the products, never the reverse.
"""
