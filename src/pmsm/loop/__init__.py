"""The closed loop: plug-in contracts and registries, the compiled engine and its block form, random streams,
the column schema and its statistics, and the Python entry points that run them."""
