"""tacdex.perception."""
