"""The lab: what the tests and the benchmarks use to drive the product from outside, as product
code so that both import it from the installed package. Network namespaces for several hosts
on one machine (netns), one `formation autopilot` process and a MAVLink client for it
(autopilot_process), a running swarm's child processes found by their titles (run_processes),
sample inputs (samples) and the I/O floor of a lockstep step (io_floor). Nothing of the product
below imports it (tests/unit/test_layers.py)."""
