"""Animation file formats: one module per format, each an encode/decode pair of plain data."""
