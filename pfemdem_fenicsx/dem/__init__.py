"""The grains: rigid discs stepped by non-smooth contact dynamics (section 3.2 and Figure 4,
points 7-8): their state and packing, contact detection, the contact solvers and their
compiled kernels, settling and static contact forces."""
