"""Small files shipped with furfit (read with ``importlib.resources.files("furfit.data")``)."""
