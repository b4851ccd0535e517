"""Robot-agnostic pieces both robots share: camera node, image conversion, bringup runner."""
