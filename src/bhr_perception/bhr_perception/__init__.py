"""Head camera (USB device, video file or simulated render), egomotion (fixation point) and colour-marker tracking."""
