"""What happens to one request: preprocess, detect, crop, pose, solve."""
