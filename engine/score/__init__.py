"""The score language: parse ``.gds`` text, check it against a corpus catalog, print it canonically."""
