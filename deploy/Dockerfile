# One image for every sensorimotor service; the command picks the service:
#   docker run sensorimotor python -m services.sim.main --scene beam
# A normal build starts from python:3.11-slim; a machine with no registry passes the
# base that deploy/offline-images.sh builds from Debian's packages.
ARG BASE_IMAGE=python:3.11-slim
FROM ${BASE_IMAGE}

ENV PYTHONUNBUFFERED=1 \
    PYTHONDONTWRITEBYTECODE=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    MUJOCO_GL=egl \
    PYTHONPATH=/app:/app/shared

# Mesa's EGL for the camera's headless rendering (the offline base has it already).
RUN if ! ldconfig -p | grep -q libEGL_mesa || ! ldconfig -p | grep -q 'libGL.so.1'; then \
      apt-get update && apt-get install -y --no-install-recommends \
        libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libopengl0 && rm -rf /var/lib/apt/lists/*; \
    fi

WORKDIR /app
# Dependencies in their own layer, before the code: the exact versions of the lock
# (deploy/lock.sh), from the wheelhouse when there is one (no network), else the index.
COPY deploy/requirements.lock /tmp/requirements.lock
COPY deploy/wheelhouse/ /wheels/
RUN if ls /wheels/*.whl >/dev/null 2>&1; then \
      pip install --no-cache-dir --no-index --find-links /wheels -r /tmp/requirements.lock; \
    else \
      pip install --no-cache-dir -r /tmp/requirements.lock; \
    fi \
 && rm -rf /wheels/* /tmp/requirements.lock

COPY shared /app/shared
COPY services /app/services
# pip compiled the dependencies' bytecode; ours now, since PYTHONDONTWRITEBYTECODE keeps
# every service start from caching it.
RUN python -m compileall -q /app/shared /app/services

# No service by default: docker-compose.yml gives each its command.
CMD ["python", "-m", "services.cli", "--help"]
