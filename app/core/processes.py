"""The one multiprocessing context of the app: control process, front door, planning workers
and console all start from one fork server.

The fork server imports the control process's, the planners' and the front door's modules
once; each of those processes then starts as a fork of it, in a few ms, without the parent's
threads. The preload names modules only (strings): importing this module imports none of
them, so the console can start its process without depending on the service's code.
"""

from __future__ import annotations

import multiprocessing

PROCESS_CONTEXT = multiprocessing.get_context("forkserver")
"""The app's multiprocessing context."""
PROCESS_CONTEXT.set_forkserver_preload(["app.control.process", "app.service.planning",
                                       "app.gateway.process"])
