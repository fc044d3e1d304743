"""facecap 3D stage (paper section 4): pure numpy/OpenCV cores, the reconstructor node on top.

:mod:`.mirror`: mirror planes and the Householder reflection (eqs. 4, 5, 12, 15).
"""
