"""One-shot colour-stripe reconstruction with a projector and two cameras (paper 000 and beyond)."""
