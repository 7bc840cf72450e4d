"""The drivers: programs that start the package's executables as child processes and run an
experiment through them over ROS 2.

- ``supervisor``: the one process supervisor (``Supervisor``, ``command``), also used by the tests'
  node helper and the node benchmark.
- ``demo`` (``ledyn_demo``, ``make demo``): the report's experiment end to end.
- ``paper_sweep``: the report's operating points through a running node.
- ``closed_loop``: tracking with and without the Coriolis/centripetal feed-forward.
"""
