"""What is done with recordings: replay, recovery of truncated files, the live view."""
