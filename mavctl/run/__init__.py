"""Flying a run: the run's assembly (runner) and the adapters that fly a session.

``runner`` turns a spec into a controller, a session and, afterwards, metrics and a verdict;
``loop`` (in process), ``netloop`` (a simulated network), ``sitl`` and ``bridge`` (UDP against
the bundled plant) and ``vehicle_link`` with ``autopilot`` (any vehicle, with its profile's
flight procedure) move the datagrams.
"""
