from .entry import main

if __name__ == "__main__":  # not when a spawned child (the real-time board, a worker) imports it again
    raise SystemExit(main())
