"""`ehss-host`, the host PC's side: runs, recordings, keys, the console."""
