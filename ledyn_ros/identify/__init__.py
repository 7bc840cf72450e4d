"""System identification of the arm from its own bags (issue 24; doc/identify.md). No ROS here.

- ``regressor``: τ = Y(q, q̇, q̈)·π, 10 standard parameters per body (Pinocchio's convention) and
  friction columns, traced like the split;
- ``base``: base parameters by pivoted QR, their combinations;
- ``data``: streamed, mergeable normal equations from any bag (zero-phase fit, decimation, Dask);
- ``estimate``: weighted least squares, physically consistent parameters (SDP, Wensing 2017);
- ``model_io``: the model loaded for identification, the identified URDF / DH YAML written back;
- ``excitation``: Fourier excitation trajectories optimised for the condition number;
- ``simulate``: truth bags for tests, benchmarks and docs;
- ``cli``: the ``ledyn_identify`` console script.
"""
