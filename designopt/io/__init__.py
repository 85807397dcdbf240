"""What a run leaves behind: run directories, plots, the animation, report tables, progress lines."""
