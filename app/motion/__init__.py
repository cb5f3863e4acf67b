"""Motion: time parameterisation of planned joint paths (see ``app.motion.trajectory``)."""
