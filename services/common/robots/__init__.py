"""Robot descriptions shipped with the repository (the FR3) and the script that makes them."""
