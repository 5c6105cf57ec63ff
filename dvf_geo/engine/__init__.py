"""The estimator of one tile pair, its modules in the method's order.

======================  ==============================================================
stage                   modules
======================  ==============================================================
1. preparation          :mod:`.sampling` (voxel grid), :mod:`.epoch` (each epoch
                        voxelised, partitioned and described; the tile's point matches)
2. partition            :mod:`.partition` (three hierarchical levels of patches)
3. descriptors          :mod:`.descriptors` (FPFH at key points)
4. coarse matching, 3D  :mod:`.coarse3d` (point matches, patch candidates)
5. coarse matching, 2D  :mod:`.views` (images and crops that see the tile),
                        :mod:`.coarse2d` (image matches lifted to 3D, patch votes)
6. refinement           :mod:`.refine` (MADD)
7. fine matching        :mod:`.fine` (RANSAC, Kabsch, ICP), :mod:`.levels` (one motion
                        per patch of a level), :mod:`.beside` (the coarser levels in a
                        helper process beside the finest)
8. integration          :mod:`.integrate` (levels, local motion selection)
9. residual and objects :mod:`.residual`, :mod:`.objects`, :mod:`.unexplained` (what no
                        level explains, registered anew; the fill)
10. uncertainty         :mod:`.uncertainty` (each vector's covariance, the backward
                        round trip), :mod:`.normal_distance` (M3C2-like, where no
                        vector fixes the normal component)
======================  ==============================================================

:func:`estimate_tile` (:mod:`.tile`) runs them in this order; :mod:`.groups` holds the
grouped-array helpers they share. The engine imports only the base layer and the libraries
(``io``, ``camera``), never the workflow or the products.
"""

from .coarse2d import Imagery
from .tile import TileEstimate, estimate_tile

__all__ = ["Imagery", "TileEstimate", "estimate_tile"]
