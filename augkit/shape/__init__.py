"""Shape space of ROI-10D (section 3.3): car assets -> TSDFs -> autoencoder -> medians."""
