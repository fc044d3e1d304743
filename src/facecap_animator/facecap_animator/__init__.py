"""facecap animation stage (paper section 5): the generic face model deformed by RBF
scattered-data interpolation; pure numpy core with the animator node on top (next issues)."""
