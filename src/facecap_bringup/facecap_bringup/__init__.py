"""facecap bringup: the ``facecap`` command, launcher, synthetic mirror rig, bags, viewer."""
