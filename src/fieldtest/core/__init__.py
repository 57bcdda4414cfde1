"""Pure computation: arrays in, arrays and numbers out. No files, no CLI, no templates."""
