"""Built-in pfslam plugins."""
