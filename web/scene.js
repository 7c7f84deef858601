// The model drawn with three.js: one mesh per MuJoCo geom and rotor site, placed every frame
// from MjData's geom_xpos/geom_xmat (z up, as MuJoCo), the rope as a line through the
// tendon's wrap points, and the goal as a green disc on the beam.
import * as THREE from "three";

const GEOM = { plane: 0, sphere: 2, capsule: 3, cylinder: 5, box: 6 };

function shape(type, size) {
  const alongZ = (g) => g.rotateX(Math.PI / 2);  // three's cylinders run along y, MuJoCo's z
  switch (type) {
    case GEOM.plane: return new THREE.PlaneGeometry(2 * size[0], 2 * size[1]);
    case GEOM.sphere: return new THREE.SphereGeometry(size[0], 24, 16);
    case GEOM.capsule: return alongZ(new THREE.CapsuleGeometry(size[0], 2 * size[1], 4, 12));
    case GEOM.cylinder: return alongZ(new THREE.CylinderGeometry(size[0], size[0], 2 * size[1], 24));
    case GEOM.box: return new THREE.BoxGeometry(2 * size[0], 2 * size[1], 2 * size[2]);
    default: return null;
  }
}

function place(obj, pos, mat, i) {
  const m = mat.subarray(9 * i, 9 * i + 9);
  obj.matrix.set(m[0], m[1], m[2], pos[3 * i], m[3], m[4], m[5], pos[3 * i + 1],
                 m[6], m[7], m[8], pos[3 * i + 2], 0, 0, 0, 1);
}

function addMeshes(scene, n, types, sizes, rgba, meshes, kind) {
  for (let i = 0; i < n; i++) {
    const g = shape(types[i], sizes.subarray(3 * i, 3 * i + 3));
    if (!g) continue;
    const c = rgba.subarray(4 * i, 4 * i + 4);
    const mesh = new THREE.Mesh(g, new THREE.MeshStandardMaterial({
      color: new THREE.Color(c[0], c[1], c[2]), transparent: c[3] < 1, opacity: c[3] }));
    mesh.matrixAutoUpdate = false;
    mesh.userData = { kind, id: i };
    scene.add(mesh);
    meshes.push(mesh);
  }
}

/** {renderer, scene, camera, meshes, rope, goal} on the canvas. */
export function makeScene(canvas, model) {
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(1);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0.86, 0.9, 0.97);
  const camera = new THREE.PerspectiveCamera(40, canvas.width / canvas.height, 0.05, 20);
  camera.up.set(0, 0, 1);
  camera.position.set(0.5, -1.6, 1.38);
  camera.lookAt(0.5, 0, 1.2);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x667788, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(0.5, -1, 3);
  scene.add(sun);
  const meshes = [];
  addMeshes(scene, model.ngeom, model.geom_type, model.geom_size, model.geom_rgba, meshes, "geom");
  const rotorRgba = new Float32Array(4 * model.nsite).fill(0.35);
  for (let i = 0; i < model.nsite; i++) rotorRgba[4 * i + 3] = 0.6;
  addMeshes(scene, model.nsite, model.site_type, model.site_size, rotorRgba, meshes, "site");
  const rope = new THREE.Line(new THREE.BufferGeometry(), new THREE.LineBasicMaterial({ color: 0x111111 }));
  scene.add(rope);
  // a green pin standing on the beam at the goal
  const pin = new THREE.CylinderGeometry(0.005, 0.005, 0.07, 16).rotateX(Math.PI / 2).translate(0, 0, 0.035);
  const goal = new THREE.Mesh(pin, new THREE.MeshBasicMaterial({ color: 0x10a040 }));
  goal.matrixAutoUpdate = false;
  scene.add(goal);
  return { renderer, scene, camera, meshes, rope, goal };
}

/** Move everything to the state of ``data`` and draw; the goal at p_g along the beam body. */
export function drawScene(s, model, data, beamBody, p_g) {
  for (const mesh of s.meshes) {
    const { kind, id } = mesh.userData;
    if (kind === "geom") place(mesh, data.geom_xpos, data.geom_xmat, id);
    else place(mesh, data.site_xpos, data.site_xmat, id);
  }
  const adr = data.ten_wrapadr[0], num = data.ten_wrapnum[0];
  s.rope.geometry.setAttribute("position", new THREE.BufferAttribute(
    Float32Array.from(data.wrap_xpos.subarray(3 * adr, 3 * (adr + num))), 3));
  const x = data.xpos.subarray(3 * beamBody, 3 * beamBody + 3);
  const R = data.xmat.subarray(9 * beamBody, 9 * beamBody + 9);
  const lift = 0.0051;  // on the beam's top face
  s.goal.matrix.set(R[0], R[1], R[2], x[0] + R[0] * p_g + R[2] * lift,
                    R[3], R[4], R[5], x[1] + R[3] * p_g + R[5] * lift,
                    R[6], R[7], R[8], x[2] + R[6] * p_g + R[8] * lift, 0, 0, 0, 1);
  s.renderer.render(s.scene, s.camera);
}
