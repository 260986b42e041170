"""The fluid particles and the remesher (the paper's Figure 4, points 1-5 and 9): the cloud and
its advection, the Delaunay triangulation and alpha shape, the walls as geometry, the
adaptation, and the bridge from the remesher's arrays to a dolfinx mesh."""
