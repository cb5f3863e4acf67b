"""The motion service: plan, approve, execute, stop and e-stop, behind one lock."""
