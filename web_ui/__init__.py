"""What the browser sees: the viser driving scene and the static pages."""
