"""The front door: the process that accepts every connection of the service's port.

The motion service's event loop serves plan requests, reads, telemetry and console traffic;
under a closed loop of such clients it is always busy, and a stop queued behind that work
waited 20-200 ms (bench/bench_safety.py). The front door (app.gateway.process) owns the
listening socket and does almost nothing per connection: it reads the request line, answers
``POST /api/stop`` and ``POST /api/estop`` itself (straight to the control process, the audit
record, the answer: app.gateway.desk), and hands every other connection, descriptor and bytes
read, to the service (app.gateway.handoff), which serves it as if it had accepted it
(app.gateway.fronted). The service answers with ``Connection: close``, so every request of a
client comes through the front door again: a stop never waits for the service's loop.

Modules: handoff (passing a connection between processes), protocol (the front door's HTTP
protocol: decide, serve or hand off), desk (stop and e-stop without the service), front_app
(the front door's FastAPI app), process (its entry point and its supervisor in the service),
fronted (the service's server behind it).
"""
