"""The live view's web side: the aiohttp server (``server.py``) and the page it serves (``static/``)."""
