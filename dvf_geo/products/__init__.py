"""What a run gives its users, read from its displacement field and the base layer only.

:mod:`.laz` (``displacements.laz``, the contract's file), :mod:`.gis` (GeoPackage layers
and QGIS styles), :mod:`.report` (HTML report), :mod:`.compare` (GNSS / total-station
check points) and :mod:`.evaluate` (scores against a simulated scene's truth).
"""
