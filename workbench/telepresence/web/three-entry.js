// The parts of three.js the telepresence viewer uses; `npm run build` bundles them (tree-shaken,
// minified) into three.bundle.min.js, which defines the global THREE. Add a name here if
// telepresence.js starts to use it.
export {
  AmbientLight, BufferAttribute, BufferGeometry, Color, ColorManagement, DirectionalLight, DoubleSide,
  LinearSRGBColorSpace, Mesh, MeshLambertMaterial, NoColorSpace, PerspectiveCamera, Scene, Texture,
  WebGLRenderer,
} from 'three';
