"""Visualization at the edge: the Rerun recording (:mod:`.recording`) and the viewer launcher (:mod:`.view`)."""
