"""Files: recorded drive data in, result tables out (atomically), and checks of output paths."""
