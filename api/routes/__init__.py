"""HTTP routers; every module here exposing ``router: fastapi.APIRouter`` is mounted by the app."""
