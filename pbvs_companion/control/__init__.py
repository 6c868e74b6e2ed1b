"""Pure gimbal control: the visual-servo rate controller and the SEARCH/ACQUIRE/TRACK/LOST modes."""
