"""Pictures people would rather look at than read (OpenCV drawing, no GUI)."""
