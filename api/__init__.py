"""omniplan's side effects: the HTTP service, the command line, storage and jobs."""
