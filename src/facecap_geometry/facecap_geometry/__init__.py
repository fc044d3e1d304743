"""facecap 3D stage (paper section 4): pure numpy/OpenCV cores, the reconstructor node on top.

One module per step:

- :mod:`.mirror`          mirror planes and the Householder reflection (eqs. 4, 5, 12, 15)
- :mod:`.projection`      the real and virtual cameras, undistortion, plumb_bob projection
- :mod:`.calibration`     Zhang camera calibration from checkerboard / ChArUco views
- :mod:`.planes`          the paper's linear method: normals, depths, averaging, ruler scale
- :mod:`.bundle`          bundle adjustment of the planes (and intrinsics) and points
- :mod:`.triangulate`     per-frame triangulation over every view, planes fixed
- :mod:`.baseline_rt`     the general-purpose R, t route of section 4.3
- :mod:`.head_pose`       Arun's method, the head frame and the facial motion (section 4.2)
- :mod:`.mirrors_file`    mirrors.yaml
- :mod:`.head_frame_file` head_frame.yaml: the head frame and neutral face of a run
- :mod:`.handover`        the node's state_dir: what a restarted reconstructor takes over
- :mod:`.reconstructor`   the stage core (``Reconstructor.update``) and the offline driver
- :mod:`.offline`         the stage's output files (``facecap reconstruct`` / ``process``)
"""
