"""The PyBullet reference bin of ops/bench/python_env_bench.py: the same task as pickfleet's
bin, built the way a PyBullet Gymnasium environment would be.

A 0.40 × 0.30 m basket (0.12 m walls) on a table; 30 objects (boxes, cylinders, spheres,
capsules, 2–6 cm) dropped above it and settled (0.01 s steps until every object moves slower
than 0.01 m/s and 1 rad/s, at most 800 steps); a top camera 0.5 m above the table (60°,
128 × 128, TinyRenderer: RGB, depth in metres, segmentation); the valid mask (≥ 2 mm above the
empty basket) on a 64 × 64 action map; a pick finds the pixel's surface point and normal (a ray
from the camera; the normal tilted back to at most 60° from vertical) and casts 7 suction rays
(centre and six at 11 mm) along the approach, from 2 cm above the contact plane, holding the
object when all seven see it within 7 mm of the plane — pickfleet's rule (`actor/sim/src/suction.rs`,
`grasp.rs`), so the two bins succeed at a like share of picks;
a held object is removed and the rest re-settled (at most 150 steps); then the camera renders
the next observation. Rewards and ends follow pickfleet's table (+0.1, −0.1, −1 at an end
without an empty bin; the end after 2 × objects actions or with an empty bin). No arm.
"""

from __future__ import annotations

import math

import numpy as np
import pybullet as p

RES, STRIDE, FOV, CAM_H = 128, 2, 60.0, 0.5
NEAR, FAR = 0.01, 2.0
DT, SETTLE_V, SETTLE_W, DROP_CAP, SETTLE_CAP = 0.01, 0.01, 1.0, 800, 150
BASKET_X, BASKET_Y, WALL_H, WALL_T = 0.40, 0.30, 0.12, 0.01
CUP_RING, RAY_RANGE, RAY_LIFT, MAX_NORMAL_DEG = 0.011, 0.007, 0.02, 60.0


class PyBulletBin:
    def __init__(self, objects: int = 30, seed: int = 0) -> None:
        self.client = p.connect(p.DIRECT)
        self.objects_n = objects
        self.rng = np.random.default_rng(seed)
        self.view = p.computeViewMatrix([0, 0, CAM_H], [0, 0, 0], [0, 1, 0])
        self.proj = p.computeProjectionMatrixFOV(FOV, 1.0, NEAR, FAR)
        self.fy = (RES / 2) / math.tan(math.radians(FOV / 2))
        self.bodies: list[int] = []

    def _static(self) -> None:
        c = self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(DT, physicsClientId=c)
        plane = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        p.createMultiBody(0, plane, physicsClientId=c)
        hx, hy, t = BASKET_X / 2, BASKET_Y / 2, WALL_T
        for half, pos in [
            ((hx + t, hy + t, t / 2), (0, 0, t / 2)),
            ((t / 2, hy + t, WALL_H / 2), (hx + t / 2, 0, WALL_H / 2)),
            ((t / 2, hy + t, WALL_H / 2), (-hx - t / 2, 0, WALL_H / 2)),
            ((hx + t, t / 2, WALL_H / 2), (0, hy + t / 2, WALL_H / 2)),
            ((hx + t, t / 2, WALL_H / 2), (0, -hy - t / 2, WALL_H / 2)),
        ]:
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=[0.6, 0.5, 0.4, 1],
                                      physicsClientId=c)
            p.createMultiBody(0, col, vis, basePosition=pos, physicsClientId=c)

    def _object(self, i: int) -> int:
        c, r = self.client, self.rng
        kind = r.integers(4)
        colour = list(r.uniform(0.1, 0.9, 3)) + [1]
        if kind == 0:
            half = list(r.uniform(0.01, 0.03, 3))
            col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=colour, physicsClientId=c)
        elif kind == 1:
            rad, h = r.uniform(0.01, 0.03), r.uniform(0.02, 0.06)
            col = p.createCollisionShape(p.GEOM_CYLINDER, radius=rad, height=h, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_CYLINDER, radius=rad, length=h, rgbaColor=colour,
                                      physicsClientId=c)
        elif kind == 2:
            rad = r.uniform(0.01, 0.03)
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=rad, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_SPHERE, radius=rad, rgbaColor=colour, physicsClientId=c)
        else:
            rad, h = r.uniform(0.01, 0.02), r.uniform(0.02, 0.04)
            col = p.createCollisionShape(p.GEOM_CAPSULE, radius=rad, height=h, physicsClientId=c)
            vis = p.createVisualShape(p.GEOM_CAPSULE, radius=rad, length=h, rgbaColor=colour,
                                      physicsClientId=c)
        pos = [r.uniform(-0.15, 0.15), r.uniform(-0.1, 0.1), WALL_H + 0.05 + 0.03 * i]
        orn = p.getQuaternionFromEuler(list(r.uniform(-math.pi, math.pi, 3)))
        return p.createMultiBody(0.1, col, vis, basePosition=pos, baseOrientation=orn,
                                 physicsClientId=c)

    def _settle(self, cap: int) -> int:
        for step in range(1, cap + 1):
            p.stepSimulation(physicsClientId=self.client)
            moving = False
            for b in self.bodies:
                v, w = p.getBaseVelocity(b, physicsClientId=self.client)
                if (v[0] ** 2 + v[1] ** 2 + v[2] ** 2) > SETTLE_V ** 2 or \
                        (w[0] ** 2 + w[1] ** 2 + w[2] ** 2) > SETTLE_W ** 2:
                    moving = True
                    break
            if not moving:
                return step
        return cap

    def _render(self):
        _, _, rgba, zbuf, seg = p.getCameraImage(
            RES, RES, self.view, self.proj, renderer=p.ER_TINY_RENDERER,
            physicsClientId=self.client)
        rgb = np.asarray(rgba, np.uint8).reshape(RES, RES, 4)[:, :, :3].copy()
        z = np.asarray(zbuf, np.float32).reshape(RES, RES)
        depth = (FAR * NEAR / (FAR - (FAR - NEAR) * z)).astype(np.float32)
        return rgb, depth, np.asarray(seg).reshape(RES, RES)

    def _obs(self):
        self.rgb, self.depth, self.seg = self._render()
        above = self.empty_depth - self.depth >= 0.002
        self.valid = above[::STRIDE, ::STRIDE].reshape(-1)
        return {"rgb": self.rgb, "depth": self.depth, "valid": self.valid}

    def reset(self):
        self._static()
        self.bodies = []
        _, self.empty_depth, _ = self._render()
        self.bodies = [self._object(i) for i in range(self.objects_n)]
        self._settle(DROP_CAP)
        self.bodies = [b for b in self.bodies if self._in_basket(b)]
        self.start, self.actions, self.picked = len(self.bodies), 0, 0
        return self._obs()

    def _in_basket(self, body: int) -> bool:
        (x, y, z), _ = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
        inside = abs(x) < BASKET_X / 2 and abs(y) < BASKET_Y / 2 and z > 0
        if not inside:
            p.removeBody(body, physicsClientId=self.client)
        return inside

    def _point(self, ix: int, iy: int) -> np.ndarray:
        d = float(self.depth[iy, ix])
        x = (ix + 0.5 - RES / 2) / self.fy * d
        y = -(iy + 0.5 - RES / 2) / self.fy * d
        return np.array([x, y, CAM_H - d])

    def _contact(self, ix: int, iy: int):
        """The surface point under pixel (ix, iy) and its approach normal, clipped as pickfleet's."""
        point = self._point(ix, iy)
        eye = np.array([0.0, 0.0, CAM_H])
        hit = p.rayTest(eye.tolist(), (eye + (point - eye) * 1.05).tolist(), physicsClientId=self.client)[0]
        n = np.array(hit[4]) if hit[0] >= 0 else np.array([0.0, 0.0, 1.0])
        if n[2] < 0:
            n = -n
        n /= max(np.linalg.norm(n), 1e-9)
        cos_max = math.cos(math.radians(MAX_NORMAL_DEG))
        if n[2] < cos_max:
            horiz = np.array([n[0], n[1], 0.0])
            horiz /= max(np.linalg.norm(horiz), 1e-9)
            n = horiz * math.sin(math.radians(MAX_NORMAL_DEG)) + np.array([0.0, 0.0, cos_max])
        return point, n

    def step(self, action: int):
        self.actions += 1
        w = RES // STRIDE
        ix, iy = (action % w) * STRIDE, (action // w) * STRIDE
        point, n = self._contact(ix, iy)
        u = np.cross(n, [1.0, 0.0, 0.0] if abs(n[0]) < 0.9 else [0.0, 1.0, 0.0])
        u /= np.linalg.norm(u)
        v = np.cross(n, u)
        offsets = [np.zeros(3)] + [CUP_RING * (u * math.cos(k * math.pi / 3) + v * math.sin(k * math.pi / 3))
                                   for k in range(6)]
        starts = [(point + o + n * RAY_LIFT).tolist() for o in offsets]
        ends = [(point + o - n * RAY_RANGE).tolist() for o in offsets]
        hits = p.rayTestBatch(starts, ends, physicsClientId=self.client)
        ids = {h[0] for h in hits}
        picked = False
        if len(ids) == 1 and (body := ids.pop()) in self.bodies:
            p.removeBody(body, physicsClientId=self.client)
            self.bodies.remove(body)
            self._settle(SETTLE_CAP)
            self.bodies = [b for b in self.bodies if self._in_basket(b)]
            picked = True
            self.picked += 1
        obs = self._obs()
        done = not self.bodies or self.actions >= 2 * self.start
        reward = 0.1 if picked else -0.1
        if done and self.bodies:
            reward = -1.0
        return obs, reward, done, {"picked": picked}
