"""Post-processing: stresses, focal-adhesion metrics, thickness fits, paper values."""
