"""OpenIGTLink to the surgical navigation system (3D Slicer with SlicerIGT, PLUS): a process
of its own (app.igtl.process), a client of the motion service over HTTP and its telemetry
WebSocket like the console. Wire format by pyigtl (app.igtl.wire), device names in
app.igtl.devices, the TCP server in app.igtl.server, the link to the service in
app.igtl.bridge."""
